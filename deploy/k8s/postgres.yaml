# The results index's database (ABSTAND_DATABASE_URL in config.yaml's Secret points here): one PostgreSQL
# server with its data on a persistent volume. The index is derived from the store, so losing this volume
# loses nothing that `abstand index rebuild` cannot refill; a managed PostgreSQL serves as well (then
# delete this file and point ABSTAND_DATABASE_URL at it).
apiVersion: v1
kind: Secret
metadata:
  name: abstand-postgres
  labels: {app.kubernetes.io/name: postgres, app.kubernetes.io/part-of: abstand}
type: Opaque
stringData:
  POSTGRES_USER: abstand
  POSTGRES_DB: abstand
  POSTGRES_PASSWORD: change-me  # the same as in ABSTAND_DATABASE_URL (config.yaml)
---
apiVersion: v1
kind: Service
metadata:
  name: postgres
  labels: {app.kubernetes.io/name: postgres, app.kubernetes.io/part-of: abstand}
spec:
  selector: {app.kubernetes.io/name: postgres}
  ports:
    - {name: postgres, port: 5432, targetPort: postgres}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: postgres
  labels: {app.kubernetes.io/name: postgres, app.kubernetes.io/part-of: abstand}
spec:
  serviceName: postgres
  replicas: 1  # one writer; the API and every worker connect to it
  selector:
    matchLabels: {app.kubernetes.io/name: postgres}
  template:
    metadata:
      labels: {app.kubernetes.io/name: postgres, app.kubernetes.io/part-of: abstand}
    spec:
      securityContext: {fsGroup: 999}  # the image's postgres user
      containers:
        - name: postgres
          image: postgres:16
          envFrom:
            - secretRef: {name: abstand-postgres}
          env:
            - {name: PGDATA, value: /var/lib/postgresql/data/pgdata}  # a folder inside the volume's root
          ports:
            - {name: postgres, containerPort: 5432}
          readinessProbe:
            exec: {command: ["pg_isready", "-U", "abstand", "-d", "abstand"]}
            periodSeconds: 5
          livenessProbe:
            exec: {command: ["pg_isready", "-U", "abstand", "-d", "abstand"]}
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /var/lib/postgresql/data}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 20Gi}  # ~1 KB a job and its indexes: 20,000 jobs a day for years
