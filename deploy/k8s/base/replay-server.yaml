# The replay server: one pod with a stable identity and its own volume for checkpoints.
apiVersion: v1
kind: Service
metadata:
  name: hwr-replay-server
  labels:
    app.kubernetes.io/name: hwr-replay-server
    app.kubernetes.io/component: replay-server
spec:
  # Headless: it also governs the StatefulSet. Clients resolve straight to the pod, and reconnect
  # with backoff while it restarts.
  clusterIP: None
  selector:
    app.kubernetes.io/name: hwr-replay-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hwr-replay-server
  labels:
    app.kubernetes.io/name: hwr-replay-server
    app.kubernetes.io/component: replay-server
spec:
  serviceName: hwr-replay-server
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: hwr-replay-server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hwr-replay-server
        app.kubernetes.io/component: replay-server
    spec:
      # Time to write a last checkpoint on SIGTERM.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: replay-server
          image: hwr
          imagePullPolicy: IfNotPresent
          env:
            - name: HWR_CONFIG
              valueFrom:
                configMapKeyRef:
                  name: hwr-run
                  key: config
          args:
            - replay-server
            - --listen=0.0.0.0:50051
            - --health-listen=0.0.0.0:8081
            - --config=/config/$(HWR_CONFIG)
            - --checkpoint-dir=/data/checkpoints
            - --token-file=/secrets/token/token
            - --tls-cert=/secrets/tls/tls.crt
            - --tls-key=/secrets/tls/tls.key
          ports:
            - name: grpc
              containerPort: 50051
            - name: health
              containerPort: 8081
          # Kubelet's gRPC probes speak neither TLS nor headers: they use the plaintext,
          # health-only port (transport::serve_health).
          startupProbe:
            grpc:
              port: 8081
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 6Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: checkpoints
              mountPath: /data/checkpoints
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
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
