# Actors: as many as you like. `kubectl scale deployment/hwr-actor --replicas=N`.
# Each streams transitions to the replay server and watches the learner's weights; neither
# endpoint needs to be up first (clients reconnect with capped exponential backoff).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hwr-actor
  labels:
    app.kubernetes.io/name: hwr-actor
    app.kubernetes.io/component: actor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: hwr-actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hwr-actor
        app.kubernetes.io/component: actor
    spec:
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: actor
          image: hwr
          imagePullPolicy: IfNotPresent
          env:
            - name: HWR_CONFIG
              valueFrom:
                configMapKeyRef:
                  name: hwr-run
                  key: config
            # One inference thread per requested core.
            - name: OMP_NUM_THREADS
              value: "1"
          args:
            - actor
            - --health-listen=0.0.0.0:8081
            - --replay=https://hwr-replay-server:50051
            - --learner=https://hwr-learner:50052
            - --config=/config/$(HWR_CONFIG)
            - --token-file=/secrets/token/token
            - --tls-ca=/secrets/tls/ca.crt
          ports:
            - name: health
              containerPort: 8081
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 8081
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /config
              readOnly: true
            - name: token
              mountPath: /secrets/token
              readOnly: true
            - name: tls
              mountPath: /secrets/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: hwr-configs
        - name: token
          secret:
            secretName: hwr-token
        - name: tls
          secret:
            secretName: hwr-tls
            # Actors need only the CA, not the servers' key.
            items:
              - key: ca.crt
                path: ca.crt
        - name: tmp
          emptyDir: {}
